"""Parameter sweeps of a scene (built-in or a user's file), locally or on a Dask cluster.

``run_sweep(scene, grid, out=...)`` runs the product of the grid, the integrators, the dts and the seeds,
each run in a worker process or a Dask task, and writes ``out/results.csv`` (one row per run, see
:mod:`particleviz.sweep.results`), ``results.parquet`` and ``summary.png``. The modules:

- :mod:`~particleviz.sweep.plan`: the runs and their order, parsing ``--seeds``/``--integrator``/``--dt``;
- :mod:`~particleviz.sweep.worker`: one run (``run_one``), what is measured and when;
- :mod:`~particleviz.sweep.execute`: local processes or Dask;
- :mod:`~particleviz.sweep.results`: the table, CSV/Parquet, written atomically, read back;
- :mod:`~particleviz.sweep.folder`: the output folder: the sweep's own files (its manifest), the lock;
- :mod:`~particleviz.sweep.resume`: the finished rows ``--resume`` takes over;
- :mod:`~particleviz.sweep.best`: the best run and its recording (``--record best``);
- :mod:`~particleviz.sweep.report`: progress bar, summary table, plot;
- :mod:`~particleviz.sweep.engine`: :func:`run_sweep`, tying them together.
"""

from __future__ import annotations

from .engine import RECORD_MODES, SweepResult, run_sweep
from .plan import MAX_RUNS, SweepError, SweepIncomplete, SweepPlan, parse_dts, parse_integrators, parse_seeds
from .worker import run_one

__all__ = ["MAX_RUNS", "RECORD_MODES", "SweepError", "SweepIncomplete", "SweepPlan", "SweepResult",
           "parse_dts", "parse_integrators", "parse_seeds", "run_one", "run_sweep"]
