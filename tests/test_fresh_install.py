"""Issue 23: what a new user meets on the README's install, in an environment made exactly as the
README's first line makes it (``python3 -m venv .venv && .venv/bin/pip install -q -e .``, no extras)
in a copy of the repository's tracked files, with its own empty numba cache.

Every built-in scene runs to its end (exit 0, recordings that read back complete, with the fresh
environment's own reader), a quick form of every ``particleviz bench`` runs, and a sweep writes its
plot: scipy and matplotlib being ordinary dependencies is checked by using them, not by reading
``pyproject.toml``. Slow (the install, then every kernel compiled once): CI runs it after the README's
test line.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from particleviz import scenes

pytestmark = [pytest.mark.slow, pytest.mark.timeout(1800)]

ROOT = Path(__file__).resolve().parents[1]

#: a quick form of every benchmark: what each one's own tests run, or its smallest sizes
BENCHES = {
    "accuracy": ["--problems", "oscillator", "--methods", "rk4,scipy:DOP853", "--jobs", "1"],
    "stability": ["--sections", "oscillator", "--jobs", "1"],
    "energy": ["--quick"],
    "constraints": ["--quick", "--repeats", "1"],
    "contact": ["--quick"],
    "speed": ["--quick", "--threads", "1", "--repeats", "1"],
    "peers": ["--quick", "--threads", "1", "--rounds", "1", "--repeats", "1"],
    "small": ["--repeats", "1", "--steps", "200"],
    "nbody": ["--sizes", "400", "--direct-sizes", "200", "--thetas", "0.5", "--threads", "1", "--repeats",
              "1", "--no-run", "--no-asm"],
    "recording": ["--particles", "5000", "--steps", "50", "--rounds", "1"],
    "mcap-writers": ["--points", "2000", "--frames", "10", "--repeat", "1"],
}

_READ = """
import json, sys, warnings
warnings.simplefilter("error")  # an incomplete recording warns: fail on it
from particleviz.record import load_recording
rec = load_recording(sys.argv[1])
print(json.dumps({"frames": len(rec.frames), "complete": rec.complete, "last": rec.frames[-1].step}))
"""


def _readme_line(n: int) -> str:
    """Line ``n`` (1 or 2) of the README's opening shell block."""
    text = (ROOT / "README.md").read_text()
    block = text.split("```sh\n", 1)[1].split("```", 1)[0].splitlines()
    assert len(block) == 2, block
    return block[n - 1]


def _env(home: Path) -> dict[str, str]:
    """The user's environment without this test run's: no PYTHONPATH, virtualenv or numba cache."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "VIRTUAL_ENV", "NUMBA_CACHE_DIR", "PYTEST_XDIST_WORKER")
           and not k.startswith("PYTEST_")}
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    env["NUMBA_CACHE_DIR"] = str(home / "numba-cache")  # empty: the fresh machine's first runs
    return env


@pytest.fixture(scope="module")
def fresh(tmp_path_factory) -> Path:
    """A copy of the tracked files where the README's first line has run (exit 0)."""
    home = tmp_path_factory.mktemp("fresh")
    clone = home / "particleviz"
    tracked = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    for rel in filter(None, tracked.decode().split("\0")):
        src = ROOT / rel
        if src.is_file():
            dst = clone / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)
    r = subprocess.run(["bash", "-c", _readme_line(1)], cwd=clone, env=_env(home), capture_output=True,
                       text=True, timeout=1500)
    assert r.returncode == 0, (r.stdout[-2000:], r.stderr[-3000:])
    return clone


def _run(clone: Path, *args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run([str(clone / ".venv" / "bin" / "particleviz"), *args], cwd=clone,
                          env=_env(clone.parent), capture_output=True, text=True, timeout=timeout)


def _read_back(clone: Path, path: Path) -> dict:
    """The recording read with the fresh environment's own reader (a warning fails)."""
    r = subprocess.run([str(clone / ".venv" / "bin" / "python"), "-c", _READ, str(path)], cwd=clone,
                       env=_env(clone.parent), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout)


def test_the_readme_first_line_records_the_cloth(fresh):
    got = _read_back(fresh, fresh / "recordings" / "cloth.rrd")
    assert got["complete"] and got["frames"] > 100


def test_the_fresh_environment_is_not_the_test_one(fresh):
    r = subprocess.run([str(fresh / ".venv" / "bin" / "python"), "-c",
                        "import particleviz, sys; print(particleviz.__file__); print(sys.prefix)"],
                       env=_env(fresh.parent), capture_output=True, text=True, timeout=60, cwd=fresh)
    where, prefix = r.stdout.split()
    assert Path(where).is_relative_to(fresh) and Path(prefix) == fresh / ".venv"
    assert Path(prefix) != Path(sys.prefix)


@pytest.mark.parametrize("name", list(scenes.SCENES))
def test_every_scene_runs_to_its_end(fresh, name):
    out = fresh / "runs"
    out.mkdir(exist_ok=True)
    rrd, mcap = out / f"{name}.rrd", out / f"{name}.mcap"
    r = _run(fresh, "run", name, "--rrd", str(rrd), "--mcap", str(mcap), "--no-progress")
    assert r.returncode == 0, (r.stdout[-2000:], r.stderr[-3000:])
    steps = getattr(scenes.load_scene(name), "DEFAULT_STEPS", 1000)
    assert f"done: {steps} steps" in r.stdout, r.stdout[-2000:]  # to its end
    for path in (rrd, mcap):
        got = _read_back(fresh, path)
        assert got["complete"] and got["frames"] >= 2, (path, got)


@pytest.mark.parametrize("bench", list(BENCHES))
def test_every_bench_runs_its_quick_form(fresh, bench):
    out = fresh / "bench" / bench
    r = _run(fresh, "bench", bench, *BENCHES[bench],
             *(["--out", str(out)] if bench not in ("small", "nbody", "recording", "mcap-writers") else []),
             timeout=1200)
    assert r.returncode == 0, (r.stdout[-2000:], r.stderr[-3000:])
    assert r.stdout.strip(), "a benchmark prints its figures"


def test_a_sweep_writes_its_plot(fresh):
    out = fresh / "sweep-out"
    r = _run(fresh, "sweep", "rope", "--grid", "links=5,10", "--steps", "200", "--jobs", "2",
             "--out", str(out), "--no-progress")
    assert r.returncode == 0, (r.stdout[-2000:], r.stderr[-3000:])
    assert (out / "summary.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = (out / "results.csv").read_text().splitlines()
    assert len(rows) == 3  # the header and one row per grid point
