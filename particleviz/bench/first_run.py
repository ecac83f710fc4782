"""First runs: ``particleviz run SCENE`` from an empty numba cache, compiling in the background or first.

For each scene and each ``--compile`` mode (``background``, ``wait``) it runs ``particleviz run SCENE``
in a fresh process on an empty cache (``NUMBA_CACHE_DIR`` in a temporary folder), timing the process's
first line (the run's announcement, printed as the first frame is recorded) and its end; it then waits
for the background compiling process to end and runs the same command again, now with a filled cache.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _compiler_running(cache: str) -> bool:
    """Whether a background compiling process of a run on ``cache`` is still alive."""
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmdline = (proc / "cmdline").read_bytes().split(b"\0")
            environ = (proc / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"particleviz.cli.background" in cmdline and f"NUMBA_CACHE_DIR={cache}".encode() in environ:
            return True
    return False


def _run(scene: str, cache: str, mode: str, out: Path) -> tuple[float, float, str]:
    """``particleviz run SCENE`` with ``mode``: (seconds to its first line, wall seconds, summary)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": cache, "PARTICLEVIZ_COMPILE": mode}
    start = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "particleviz", "run", scene, "--rrd", str(out),
                             "--no-progress"], stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
                            env=env)
    assert proc.stdout is not None
    first, summary = None, ""
    for line in proc.stdout:
        first = time.perf_counter() - start if first is None else first
        summary = line.strip() if line.startswith("done") else summary
    if proc.wait() != 0:
        raise RuntimeError(f"particleviz run {scene} (--compile {mode}) failed with status {proc.returncode}")
    return first or 0.0, time.perf_counter() - start, summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="particleviz bench first-run", description=__doc__.split("\n\n")[0])
    parser.add_argument("scenes", nargs="*", default=["rope", "cloth"],
                        help="built-in scenes (default: rope cloth)")
    args = parser.parse_args(argv)
    print(f"{'scene':<10}{'--compile':<12}{'first line s':>13}{'wall s':>9}{'compiler ends s':>17}"
          f"{'next run s':>12}")
    with tempfile.TemporaryDirectory(prefix="particleviz-bench-first-") as tmp:
        for scene in args.scenes:
            for mode in ("background", "wait"):
                cache = os.path.join(tmp, f"cache-{scene}-{mode}")
                first, wall, summary = _run(scene, cache, mode, Path(tmp) / f"{scene}-{mode}.rrd")
                t0 = time.perf_counter()
                while _compiler_running(cache):
                    time.sleep(0.25)
                ended = time.perf_counter() - t0
                _, again, _ = _run(scene, cache, mode, Path(tmp) / f"{scene}-{mode}-again.rrd")
                print(f"{scene:<10}{mode:<12}{first:>13.2f}{wall:>9.2f}{ended:>17.1f}{again:>12.2f}",
                      flush=True)
                print(f"    {summary}", flush=True)
    print("compiler ends: seconds after the first run until its background compiling process had ended")
    return 0
