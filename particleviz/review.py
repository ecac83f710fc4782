"""Regenerate the review set: one small ``.rrd`` per built-in scene in ``recordings/review/``.

Run from the repository root::

    particleviz record-review            # or: python -m particleviz.review
    particleviz record-review worm rope  # only some scenes
    particleviz record-review --out /tmp/review

Each file must stay under :data:`MAX_BYTES` (2 MB) so the set can be committed; the command fails
(exit 1) naming any file that does not. Steps and recording interval are chosen per scene so the motion
is still visible; two scenes are built smaller than their defaults because even a single frame of the
default would be too big (see :data:`REVIEW`). Files are written to a temporary name and renamed when
complete, so an interrupted regeneration never leaves a half-written review file.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import scenes

#: every review file must be smaller than this (bytes): "under 2 MB"
MAX_BYTES = 2_000_000
#: default output folder, relative to the current directory (run from the repository root)
DEFAULT_OUT = Path("recordings") / "review"


@dataclass(frozen=True)
class Review:
    """How one scene is recorded for review: steps, every k-th step, ``build()`` options, and whether
    the frames carry velocities (they double a frame: off where the file would pass 2 MB)."""

    steps: int
    every: int
    options: dict[str, Any] = field(default_factory=dict)
    note: str = ""
    velocities: bool = True


def _review_of(name: str) -> Review:
    """A scene's ``REVIEW`` settings (its own steps and every where it gives none)."""
    module = scenes.load_scene(name)
    spec = dict(getattr(module, "REVIEW", {}))
    return Review(int(spec.get("steps", scenes.default_steps(module))),
                  int(spec.get("every", scenes.default_every(module))),
                  dict(spec.get("options", {})), str(spec.get("note", "")),
                  bool(spec.get("velocities", True)))


#: the review set, from each scene's ``REVIEW``; seed 0 and each scene's own dt and integrator throughout
REVIEW: dict[str, Review] = {name: _review_of(name) for name in scenes.SCENES}


def record(name: str, out: Path, review: Review | None = None) -> tuple[Path, int, int, float]:
    """Record scene ``name`` into ``out/NAME.rrd``; returns (path, frames, bytes, wall seconds)."""
    from .record import RerunSink

    review = review or REVIEW[name]
    module = scenes.load_scene(name)
    sim = module.build(seed=0, **review.options)
    sim.extra.update({"review": True, "seed": 0, **{f"option_{k}": v for k, v in review.options.items()}})
    path = out / f"{name}.rrd"
    tmp = out / f".{name}.rrd.partial"
    t0 = time.perf_counter()
    try:
        summary = sim.run(steps=review.steps, every=review.every,
                          sinks=[RerunSink(tmp, velocities=None if review.velocities else False)])
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path, summary.frames, path.stat().st_size, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="particleviz record-review",
        description="Regenerate the review recordings (one small .rrd per scene, each under 2 MB).",
    )
    parser.add_argument("scenes", nargs="*", metavar="SCENE", help=f"scenes to record (default: all: "
                        f"{', '.join(REVIEW)})")
    parser.add_argument("--out", default=str(DEFAULT_OUT), help=f"output folder (default {DEFAULT_OUT})")
    parser.add_argument("--max-bytes", type=int, default=MAX_BYTES, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    unknown = [s for s in args.scenes if s not in REVIEW]
    if unknown:
        parser.error(f"unknown scene {unknown[0]!r}; choose from {', '.join(REVIEW)}")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        parser.error(f"--out {out}: cannot create folder: {exc.strerror or exc}")
    too_big = []
    for name in args.scenes or list(REVIEW):
        path, frames, size, wall = record(name, out)
        flag = "" if size < args.max_bytes else f"  TOO BIG (limit {args.max_bytes:,} bytes)"
        print(f"{name:<10} {frames:4d} frames  {size / 1e6:5.2f} MB  {wall:5.1f} s  {path}{flag}", flush=True)
        if flag:
            too_big.append(f"{path} ({size:,} bytes)")
    if too_big:
        print(f"particleviz: error: review files over {args.max_bytes:,} bytes: {', '.join(too_big)}",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
