"""``particleviz warm``: compile, once and visibly, the kernels the built-in scenes' runs use.

A scene's first run on a machine waits for numba to compile its kernels (the cloth's ~30-70 s); numba
keeps them in its on-disk cache, so every later run loads them in a fraction of a second. ``warm`` pays
that once, up front, with a line per scene as it finishes: it runs each scene to its end exactly as
``particleviz run SCENE`` does, recording an ``.rrd`` and an MCAP into a temporary folder (so the
recorders' kernels are compiled too), in as many worker processes as there are cores. What a scene
compiles is what it uses; nothing else is compiled.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

from .. import scenes
from ..cpus import usable_cpus
from .errors import CliError, RunFailed

#: ``particleviz run``'s summary line: the compile time it reports apart from the run
_COMPILING = re.compile(r"([0-9.]+) s of it compiling kernels")


def cmd_warm(args: argparse.Namespace) -> int:
    names = list(args.scenes) or list(scenes.SCENES)
    unknown = [n for n in names if n not in scenes.SCENES]
    if unknown:
        raise CliError(f"unknown scene {unknown[0]!r}; choose from {', '.join(scenes.SCENES)}")
    jobs = args.jobs or usable_cpus()
    print(f"particleviz warm: compiling the kernels of {len(names)} scene(s), {jobs} at a time "
          f"(numba's cache: {os.environ.get('NUMBA_CACHE_DIR') or 'next to the package'})", flush=True)
    start = time.perf_counter()
    failed: list[str] = []
    with tempfile.TemporaryDirectory(prefix="particleviz-warm-") as tmp, \
            ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = {pool.submit(_run_scene, name, Path(tmp)): name for name in names}
        for done, future in enumerate(as_completed(futures), 1):
            name = futures[future]
            ok, seconds, compiling, error = future.result()
            if ok:
                said = (f", {compiling:.1f} s of it compiling" if compiling is not None
                        else ", nothing left to compile")
                print(f"  [{done}/{len(names)}] {name}: {seconds:.1f} s{said}", flush=True)
            else:
                failed.append(name)
                print(f"  [{done}/{len(names)}] {name}: failed: {error}", file=sys.stderr, flush=True)
    wall = time.perf_counter() - start
    if failed:
        raise RunFailed(f"warm: {', '.join(failed)} failed (see above); the other scenes are compiled")
    print(f"done: {len(names)} scene(s) in {wall:.1f} s; their runs now start without compiling", flush=True)
    return 0


def _run_scene(name: str, tmp: Path) -> tuple[bool, float, float | None, str]:
    """``particleviz run NAME`` into ``tmp``: (ok, wall seconds, compile seconds it reported, error)."""
    cmd = [sys.executable, "-m", "particleviz", "run", name, "--rrd", str(tmp / f"{name}.rrd"),
           "--mcap", str(tmp / f"{name}.mcap"), "--no-progress", "--compile", "wait"]
    start = time.perf_counter()
    r = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True, check=False)
    seconds = time.perf_counter() - start
    if r.returncode != 0:
        lines = (r.stderr or r.stdout).strip().splitlines()
        return False, seconds, None, lines[-1] if lines else f"exit status {r.returncode}"
    found = _COMPILING.search(r.stdout)
    return True, seconds, float(found.group(1)) if found else None, ""
