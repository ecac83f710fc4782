"""Fuzzing ``particleviz sweep`` in-process (issue 24, "the fuzz test drives sweeps ... too"): random grids,
seeds, ``--set`` values and ``--out`` folders (fresh, holding the user's own files, or empty) on the
pendulum scene with a few steps, one local worker, no plot and no progress bar.

Every call exits 0 or 2. Exit 2 prints one line on stderr; exit 0 leaves ``results.csv`` with exactly one
row per grid point x seed. Either way the user's own files in ``--out`` are never touched.
"""

from __future__ import annotations

import csv
import itertools
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from particleviz import cli

pytestmark = pytest.mark.timeout(600)

FAST = settings(max_examples=6, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
DEEP = settings(max_examples=100, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

#: the pendulum's parameters (`particleviz list --params pendulum`) and one it does not have
names = st.sampled_from(["theta1", "length", "ks", "kd", "bogus"])
#: mostly good values, some the parameters' declared ranges refuse, and junk
values = st.sampled_from(["1", "0.5", "2", "0", "-1", "'x'", "nan", "1e400", "", "[1]"])
seeds = st.sampled_from(["0", "0-1", "0,2", "3", "-1", "1-0", "a", "0-", ""])
USER_FILES = {"notes.txt": "my notes\n", "runs/precious_experiment.rrd": "not really a recording",
              "summary.png": "my own plot"}


def seed_count(text: str) -> int:
    """How many seeds ``text`` names when it is a valid --seeds (else 0)."""
    total = 0
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        total += int(hi) - int(lo) + 1 if hi else 1
    return total


@st.composite
def sweeps(draw) -> tuple[list[str], dict]:
    grid = draw(st.lists(st.tuples(names, st.lists(values, min_size=1, max_size=2, unique=True)),
                         min_size=0, max_size=2, unique_by=lambda g: g[0]))
    fixed = draw(st.lists(st.tuples(names, values), max_size=1))
    seed = draw(seeds)
    out = draw(st.sampled_from(["fresh", "fresh", "user files", "empty string"]))
    args = ["sweep", "pendulum", "--steps", str(draw(st.integers(1, 3))), "--jobs", "1", "--no-plot",
            "--no-progress", "--seeds", seed]
    for name, vals in grid:
        args += ["--grid", f"{name}={','.join(vals)}"]
    for name, val in fixed:
        args += ["--set", f"{name}={val}"]
    return args, {"grid": grid, "seeds": seed, "out": out}


def check_sweep(args: list[str], info: dict, tmp: Path, capsys) -> None:
    out = tmp / "out"
    out.mkdir()
    if info["out"] == "user files":
        for name, text in USER_FILES.items():
            (out / name).parent.mkdir(parents=True, exist_ok=True)
            (out / name).write_text(text)
    before = {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in out.rglob("*") if p.is_file()}
    argv = [*args, "--out", "" if info["out"] == "empty string" else str(out)]
    capsys.readouterr()
    rc = cli.main(argv)
    err = capsys.readouterr().err
    assert rc in (0, 2), (rc, argv, err)
    event(f"exit {rc}")
    for p, (data, mtime) in before.items():  # the user's files: never deleted, rewritten or touched
        assert p.is_file() and p.read_bytes() == data and p.stat().st_mtime_ns == mtime, (p, argv)
    if rc == 2:
        lines = [line for line in err.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith("particleviz: "), (argv, err)
        return
    assert info["out"] != "empty string", argv  # --out "" is refused, never the current directory
    with open(out / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    points = [dict(zip([n for n, _ in info["grid"]], combo, strict=True))
              for combo in itertools.product(*[v for _, v in info["grid"]])]
    assert len(rows) == len(points) * seed_count(info["seeds"]), (argv, len(rows))
    assert len({r["key"] for r in rows}) == len(rows)  # one row per grid point x seed, none twice


@FAST
@given(case=sweeps())
def test_random_sweeps_exit_cleanly_and_tabulate_every_run(case, tmp_path_factory, capsys):
    check_sweep(*case, tmp_path_factory.mktemp("sweep"), capsys)


@pytest.mark.slow
@DEEP
@given(case=sweeps())
def test_random_sweeps_exit_cleanly_and_tabulate_every_run_deep(case, tmp_path_factory, capsys):
    check_sweep(*case, tmp_path_factory.mktemp("sweep"), capsys)
