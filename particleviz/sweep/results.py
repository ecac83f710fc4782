"""The sweep's table: one row per run, as ``results.csv`` (and ``results.parquet``), read back to resume.

Columns, in order:

- ``run``: the row's place in the grid order (0-based);
- one column per scene parameter (the ``--grid`` names, then the ``--set`` ones);
- ``seed``, ``integrator`` and ``dt`` (s) as really used (the scene's own when not given), ``steps``;
- ``outcome``: ``ok``, ``unstable`` or ``error``; ``fail_step`` (1 = first step) and ``fail_time`` (s, at
  the start of that step) for ``unstable`` rows;
- ``energy_initial``, ``energy_final``, ``energy_peak``: total energy, kinetic + potential, J (see
  :mod:`particleviz.sweep.worker` for when it is read); ``energy_final`` is empty unless ``ok``;
- the scene's metrics, one column each (prefixed ``metric_`` where a name clashes with a column above;
  a run whose metrics would then share a column, say ``key`` and ``metric_key``, is an ``error`` row);
- ``wall_time_s``: wall-clock seconds of the run (build, run, metrics, recording): the only column that
  differs between two sweeps of the same grid;
- ``message``: the error's first line for ``unstable``/``error`` rows; ``recording``: the run's ``.rrd``
  relative to the output folder, or empty; ``key``: what identifies the run for ``--resume``.

The CSV is rewritten (to a temporary file, then renamed over the old one) each time a run finishes, so
it always holds every finished run, in grid order, and a killed sweep loses nothing that finished. A
failed write (a full disk) removes the temporary file and raises an ``OSError`` naming the file.

Read back (``--resume``), a row's parameters come from its run (its key says they are equal) and its
metric cells are parsed by the types recorded in ``sweep.json`` (:func:`value_types`); rewritten, its
parameter and metric cells are the text read, unchanged.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ..params import parse_value

BEFORE = ["seed", "integrator", "dt", "steps", "outcome", "fail_step", "fail_time",
          "energy_initial", "energy_final", "energy_peak"]
AFTER = ["wall_time_s", "message", "recording", "key"]
_INTS = {"run", "seed", "steps", "fail_step"}
_FLOATS = {"dt", "fail_time", "energy_initial", "energy_final", "energy_peak", "wall_time_s"}
_TEXTS = {"integrator", "outcome", "message", "recording", "key"}
#: the numeric columns every row has (besides the scene's metrics), usable as ``--metric``
BUILTIN_METRICS = ["energy_final", "energy_peak", "energy_initial", "fail_step", "fail_time", "wall_time_s"]


def metric_column(name: str, params: Iterable[str]) -> str:
    """The column of a scene metric: its name, or ``metric_NAME`` where that clashes with a column."""
    taken = {"run", *params, *BEFORE, *AFTER}
    return f"metric_{name}" if name in taken else name


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file, removed if anything fails; an ``OSError``
    (a full disk: ``[Errno 28]``) names ``path``."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(exc, OSError) and exc.filename is None:
            raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from None
        raise


def _metric_clash(metrics: Iterable[str], params: Iterable[str]) -> str | None:
    seen: dict[str, str] = {}
    for name in metrics:
        column = metric_column(name, params)
        if column in seen:
            return (f"metrics() returns {seen[column]!r} and {name!r}, both stored as column {column!r} "
                    f"({column!r} is what a metric named like a table column is renamed to): rename one")
        seen[column] = name
    return None


def make_row(task: dict[str, Any], result: dict[str, Any], recording: str = "") -> dict[str, Any]:
    """The table row of a finished run: the task's parameters with the worker's result."""
    clash = _metric_clash(result.get("metrics") or {}, task["params"])
    if clash is not None:  # never one metric silently over another: the run is an error
        result = dict(result, outcome="error", message=clash, metrics={})
    row: dict[str, Any] = {"run": task["index"], **task["params"]}
    row.update(
        seed=task["seed"], integrator=result.get("integrator") or task.get("integrator") or "",
        dt=result.get("dt") if result.get("dt") is not None else task.get("dt"),
        steps=result.get("steps"), outcome=result["outcome"], fail_step=result.get("fail_step"),
        fail_time=result.get("fail_time"), energy_initial=result.get("energy_initial"),
        energy_final=result.get("energy_final") if result["outcome"] == "ok" else None,
        energy_peak=result.get("energy_peak"),
    )
    for name, value in (result.get("metrics") or {}).items():
        row[metric_column(name, task["params"])] = value
    row.update(wall_time_s=result.get("wall_time_s"), message=result.get("message", ""),
               recording=recording, key=task["key"])
    return row


def columns(rows: Sequence[dict[str, Any]], params: Sequence[str]) -> list[str]:
    """The header: fixed columns around the parameters and the metrics (first-seen order)."""
    fixed = {"run", *params, *BEFORE, *AFTER}
    metrics: list[str] = []
    for row in rows:
        for name in row:
            if name not in fixed and name not in metrics:
                metrics.append(name)
    return ["run", *params, *BEFORE, *metrics, *AFTER]


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(float(value))  # round-trips exactly
    return str(value)


def write_csv(path: Path, rows: Sequence[dict[str, Any]], params: Sequence[str],
              as_read: Mapping[str, Mapping[str, str]] | None = None) -> None:
    """Write ``rows`` (already in grid order) to ``path`` atomically (temporary file, then rename).

    ``as_read``: ``{key: {column: text}}`` of rows read back from a table: their parameter and metric
    cells are written as that text, unchanged.
    """
    header = columns(rows, params)
    verbatim = set(header) - {"run", *BEFORE, *AFTER}
    as_read = as_read or {}
    buffer = io.StringIO(newline="")
    writer = csv.writer(buffer)
    writer.writerow(header)
    for row in rows:
        cells = as_read.get(row.get("key", ""), {})
        writer.writerow([cells[c] if c in verbatim and c in cells else _cell(row.get(c)) for c in header])
    write_atomic(path, buffer.getvalue().encode())


def write_cells(path: Path, rows: Sequence[Mapping[str, str]]) -> None:
    """Write rows of cell texts (as :func:`read_cells` returns them) to ``path``, as they are; the header
    is every column, in first-seen order."""
    header: dict[str, None] = {}
    for row in rows:
        header.update(dict.fromkeys(row))
    buffer = io.StringIO(newline="")
    writer = csv.writer(buffer)
    writer.writerow(header)
    for row in rows:
        writer.writerow([row.get(c, "") for c in header])
    write_atomic(path, buffer.getvalue().encode())


def value_types(row: Mapping[str, Any], params: Iterable[str]) -> dict[str, str]:
    """``{column: type name}`` of a row's metric cells (``bool``, ``int``, ``float``, ``str``), to read
    them back as they were (``'1'`` stays a string, ``'None'`` is not empty)."""
    fixed = {"run", *params, *BEFORE, *AFTER}
    return {c: type(v).__name__ for c, v in row.items() if c not in fixed and v is not None}


def _bool(text: str) -> bool:
    return {"True": True, "False": False}[text]


_AS: dict[str, Callable[[str], Any]] = {"str": str, "int": int, "float": float, "bool": _bool}


def _parse_typed(column: str, text: str, kinds: Sequence[str]) -> Any:
    if text == "":
        return None
    if len(kinds) == 1 and kinds[0] in _AS:
        with contextlib.suppress(ValueError, KeyError):
            return _AS[kinds[0]](text)
    value = _parse(column, text)
    if type(value).__name__ not in kinds and "str" in kinds:
        return text
    return value


def _parse(column: str, text: str) -> Any:
    if text == "":
        return "" if column in _TEXTS else None
    if column in _TEXTS:
        return text
    if column in _INTS:
        return int(text)
    if column in _FLOATS:
        return float(text)
    value = parse_value(text)
    if isinstance(value, str) and value.lower() in ("nan", "inf", "-inf", "+inf"):
        return float(value)
    return value


def read_cells(path: Path) -> list[dict[str, str]]:
    """The rows of a ``results.csv`` as the text of their cells."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames is None or "key" not in reader.fieldnames:
            raise ValueError(f"{path} is not a particleviz sweep table (no key column)")
        return [{c: row.get(c) or "" for c in reader.fieldnames} for row in reader]


def parse_row(cells: Mapping[str, str], types: Mapping[str, Sequence[str]] | None = None) -> dict[str, Any]:
    """A row's cells with their types back: by ``types`` (``{column: [type names]}``, see
    :func:`value_types`) where given, else as Python literals (as ``--grid`` values are); empty cells
    are None (``""`` in text columns)."""
    types = types or {}
    return {c: _parse_typed(c, t, types[c]) if c in types and c not in _TEXTS | _INTS | _FLOATS
            else _parse(c, t) for c, t in cells.items()}


def read_csv(path: Path, types: Mapping[str, Sequence[str]] | None = None) -> list[dict[str, Any]]:
    """The rows of a ``results.csv`` written by :func:`write_csv`, with their types back (see
    :func:`parse_row`)."""
    return [parse_row(cells, types) for cells in read_cells(path)]


def write_parquet(path: Path, rows: Sequence[dict[str, Any]], params: Sequence[str]) -> str | None:
    """Write ``rows`` as Parquet; returns None, or why not (pyarrow missing, mixed-type columns)."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return "pyarrow is not installed"
    header = columns(rows, params)
    data: dict[str, list] = {}
    for c in header:
        values = [row.get(c) for row in rows]
        if c in _FLOATS:
            values = [math.nan if v is None else float(v) for v in values]
        kinds = {type(v) for v in values if v is not None}
        if kinds == {int, float}:
            values = [None if v is None else float(v) for v in values]
        elif len(kinds) > 1:  # e.g. a parameter given as 3 and as 'a': keep the CSV's text
            values = [None if v is None else _cell(v) for v in values]
        data[c] = values
    try:
        table = pa.table(data)
    except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
        return f"cannot tabulate the rows ({exc})"
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    write_atomic(path, sink.getvalue().to_pybytes())
    return None
