"""What a sweep shows: the progress bar on stderr, the summary table and ``summary.png``."""

from __future__ import annotations

import io
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

from .results import write_atomic


def _clock(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


class Progress:
    """``sweep [#####.....] 7/12 runs, 1 failed, 00:42 elapsed, ~00:31 left`` on ``stream``.

    On a terminal the line is redrawn in place (at most 5 times a second); otherwise a line is printed
    when a run fails, every 10 % of the runs, and at most every 15 s for the rest. The time left is the
    mean wall time per run finished so far (in this invocation) times the runs left.
    """

    def __init__(self, total: int, done: int = 0, failed: int = 0, stream: TextIO | None = None,
                 enabled: bool = True) -> None:
        self.total, self.done, self.failed = total, done, failed
        self.start_done = done
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled and total > 0
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()
        self.last = -math.inf
        self.step = max(1, total // 10)

    def line(self) -> str:
        elapsed = time.perf_counter() - self.t0
        width = 24
        filled = int(width * self.done / max(self.total, 1))
        ran = self.done - self.start_done
        left = self.total - self.done
        eta = f", ~{_clock(elapsed / ran * left)} left" if ran and left else ""
        return (f"sweep [{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} runs, "
                f"{self.failed} failed, {_clock(elapsed)} elapsed{eta}")

    def update(self, outcome: str, label: str = "") -> None:
        """One more run finished with ``outcome`` (``ok``, ``unstable`` or ``error``)."""
        self.done += 1
        bad = outcome != "ok"
        self.failed += bad
        if not self.enabled:
            return
        now = time.perf_counter()
        if self.tty:
            if now - self.last >= 0.2 or self.done == self.total:
                self._say("\r" + self.line() + "\x1b[K")
                self.last = now
            return
        if bad or self.done % self.step == 0 or self.done == self.total or now - self.last >= 15:
            extra = f" (last: {label} {outcome})" if bad and label else ""
            self._say(self.line() + extra + "\n")
            self.last = now

    def close(self) -> None:
        if self.enabled and self.tty:
            self._say("\n")

    def _say(self, text: str) -> None:
        """Write ``text``; a stream that fails (the terminal closed: EIO after a hangup) ends the bar,
        never the sweep."""
        try:
            self.stream.write(text)
            self.stream.flush()
        except (OSError, ValueError):  # ValueError: a closed file
            self.enabled = False


def _fmt(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.6g}"
    return str(value)


def summary_table(rows: Sequence[dict[str, Any]], show: Sequence[str], metric: str,
                  best: dict[str, Any] | None, maximize: bool = False, limit: int = 30) -> str:
    """A plain-text table of the runs (the ``limit`` best by ``metric`` when there are more).

    ``show`` are the identifying columns (parameters, and seed/integrator/dt where they vary); the best
    run is marked with ``*``.
    """
    cols = [*show, "outcome", metric]
    if metric != "energy_final":
        cols.append("energy_final")
    picked = list(rows)
    note = ""
    if len(picked) > limit:
        ranked = [(v, r) for r in picked if (v := _number(r.get(metric))) is not None]
        sign = -1.0 if maximize else 1.0
        order = sorted(range(len(ranked)), key=lambda i: sign * ranked[i][0])
        picked = [ranked[i][1] for i in order[:limit]]
        note = f"({len(picked)} best of {len(rows)} runs by {metric}; all of them are in results.csv)"
    cells = [[_fmt(r.get(c)) for c in cols] for r in picked]
    if any(r.get("outcome") != "ok" for r in picked):
        cols.append("note")
        for r, row in zip(picked, cells, strict=True):
            row.append(_failure(r))
    marks = ["*" if best is not None and r is best else " " for r in picked]
    widths = [max([len(c)] + [len(row[i]) for row in cells]) for i, c in enumerate(cols)]
    lines = ["  " + "  ".join(c.ljust(w) for c, w in zip(cols, widths, strict=True))]
    for mark, row in zip(marks, cells, strict=True):
        lines.append(mark + " " + "  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)))
    if note:
        lines.append(note)
    return "\n".join(line.rstrip() for line in lines)


def _failure(row: dict[str, Any]) -> str:
    if row.get("outcome") == "unstable":
        return f"non-finite at step {row.get('fail_step')} (t = {_fmt(row.get('fail_time'))} s)"
    if row.get("outcome") == "error":
        text = str(row.get("message") or "")
        return text if len(text) <= 60 else text[:57] + "..."
    return ""


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    value = float(value)
    return None if math.isnan(value) else value


def plot_summary(rows: Sequence[dict[str, Any]], x_name: str, line_names: Sequence[str], metric: str,
                 path: Path, title: str) -> str | None:
    """Plot ``metric`` against ``x_name``, one line per combination of ``line_names`` values.

    Rows that share the x value and the line (other seeds, other parameters) are averaged, with their
    min-max range shaded. Runs that are not ``ok`` or whose metric is not a number are left out (the
    title counts them). Returns None, or why no plot was made (matplotlib missing, nothing to plot).
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return "matplotlib is not installed (pip install 'particleviz[plot]')"
    good = [r for r in rows if r.get("outcome") == "ok" and _number(r.get(metric)) is not None]
    if not good:
        return f"no run finished with a numeric {metric}"
    xs: list[Any] = []
    for r in rows:
        if r.get(x_name) not in xs:
            xs.append(r.get(x_name))
    numeric = all(_number(x) is not None for x in xs)
    lines: dict[tuple, dict[Any, list[float]]] = {}
    for r in good:
        label = tuple(r.get(n) for n in line_names)
        lines.setdefault(label, {}).setdefault(r.get(x_name), []).append(float(r[metric]))
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=100)
    for label, points in lines.items():
        order = [x for x in xs if x in points]
        px = [float(x) for x in order] if numeric else [xs.index(x) for x in order]
        ys = [points[x] for x in order]
        mean = [sum(v) / len(v) for v in ys]
        text = ", ".join(f"{n}={_fmt(v)}" for n, v in zip(line_names, label, strict=True)) or metric
        (line,) = ax.plot(px, mean, marker="o", label=text)
        if any(len(v) > 1 for v in ys):
            ax.fill_between(px, [min(v) for v in ys], [max(v) for v in ys], color=line.get_color(), alpha=0.2)
    if numeric:
        positive = [float(x) for x in xs if float(x) > 0]
        if len(positive) == len(xs) and max(positive) / min(positive) >= 50:
            ax.set_xscale("log")
        if len(xs) <= 10:  # label the swept values themselves
            ax.set_xticks([float(x) for x in xs], [_fmt(x) for x in xs])
            ax.minorticks_off()
    else:
        ax.set_xticks(range(len(xs)), [_fmt(x) for x in xs])
    ax.set_xlabel(x_name)
    ax.set_ylabel(metric)
    left_out = len(rows) - len(good)
    ax.set_title(title + (f" ({left_out} of {len(rows)} runs failed: not plotted)" if left_out else ""),
                 fontsize=10)
    if line_names:
        ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    image = io.BytesIO()
    fig.savefig(image, format="png")
    plt.close(fig)
    write_atomic(path, image.getvalue())
    return None
