"""Regenerate the viewer screenshots in ``docs/screens/``: every built-in scene in Rerun's web viewer and
in ``particleviz view``'s replay page, and the cloth's live page after its run.

Run from the repository root (needs Debian's ``chromium``; everything is served on 127.0.0.1)::

    particleviz screenshots                 # or: python -m particleviz.shots
    particleviz screenshots cloth flow --out /tmp/screens

Each scene is recorded as in the review set (:mod:`particleviz.review`) into a temporary folder, shown,
captured at 1280×800 and saved downscaled to 640 px wide (each PNG well under 150 KB). The command
prints, per picture, the share of the view that is drawn and the drawn box's share, and exits 1 when a
scene is not in frame (drawn share under 1 %).
"""

from __future__ import annotations

import argparse
import functools
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

from .. import review
from .capture import capture, capture_virtual, rerun_ready, rerun_view_region, viser_ready, viser_view_region
from .chromium import Browser
from .pixels import save_small

W, H = 1280, 800
DEFAULT_OUT = Path("docs") / "screens"


def shoot_rerun(browser: Browser, rrd: Path) -> tuple:
    from .rerun_web import RerunWebViewer

    with RerunWebViewer(rrd) as viewer:
        try:
            region, ready = rerun_view_region(W, H), rerun_ready(W, H)
            return capture(browser, viewer.url, region, ready=ready, timeout=60.0)
        finally:
            browser.blank()


#: viser's toast "Software WebGL rendering detected" is about the screenshot machine (SwiftShader), not
#: the page: hidden in the screenshots only, by a style rule sent with the page's GUI
_HIDE_TOASTS = '<style>[class*="mantine-Notification"] { display: none !important; }</style>'


def shoot_replay(rrd: Path) -> tuple:
    from ..viewer import serve_recording
    from .rerun_web import free_port

    viewer = serve_recording(rrd, "127.0.0.1", free_port(), autoplay=False, open_message=False)
    viewer.server.gui.add_html(_HIDE_TOASTS)
    try:
        viewer.show(len(viewer.frames) * 2 // 3)  # mid-motion
        return capture_virtual(viewer.url + "/", viser_view_region(W, H), W, H, ready=viser_ready(W, H))
    finally:
        viewer.stop()


def shoot_live(name: str) -> tuple:
    from .. import scenes
    from ..record.viser_sink import ViserSink
    from .rerun_web import free_port

    # the scene as `particleviz run NAME --serve` makes it (the README shows this picture), not the
    # review recording's smaller form
    module = scenes.load_scene(name)
    sim = module.build(seed=0)
    sink = ViserSink(port=free_port(), open_message=False, keep_alive=True)
    try:
        sim.run(steps=scenes.default_steps(module), every=scenes.default_every(module), sinks=[sink])
        sink.server.gui.add_html(_HIDE_TOASTS)
        return capture_virtual(sink.url + "/", viser_view_region(W, H), W, H, ready=viser_ready(W, H))
    finally:
        sink.stop()


def scenes_to_shoot(requested: list[str] | None = None) -> list[str]:
    """The scenes ``particleviz screenshots`` pictures: those ``requested``, or every scene of the review
    set (every scene discovered in ``particleviz/scenes/``, a dropped-in file included)."""
    return list(requested) if requested else list(review.REVIEW)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="particleviz screenshots",
        description="Regenerate docs/screens/: every scene in Rerun's web viewer and in the viser replay "
        "page, plus the cloth's live page after its run (headless chromium, 127.0.0.1 only).",
    )
    parser.add_argument("scenes", nargs="*", metavar="SCENE", help="scenes (default: all)")
    parser.add_argument("--out", default=str(DEFAULT_OUT), help=f"output folder (default {DEFAULT_OUT})")
    parser.add_argument("--width", type=int, default=640, help="saved width in pixels (default 640)")
    args = parser.parse_args(argv)
    names = scenes_to_shoot(args.scenes)
    unknown = [n for n in names if n not in review.REVIEW]
    if unknown:
        parser.error(f"unknown scene {unknown[0]!r}; choose from {', '.join(review.REVIEW)}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    bad: list[str] = []
    with tempfile.TemporaryDirectory() as tmp, Browser(W, H) as browser:
        jobs: list[tuple[str, Callable[[], tuple]]] = []
        for name in names:
            rrd, _frames, _size, _wall = review.record(name, Path(tmp))
            jobs += [(f"rerun_{name}", functools.partial(shoot_rerun, browser, rrd)),
                     (f"viser_{name}", functools.partial(shoot_replay, rrd))]  # fmt: skip
        if "cloth" in names:
            jobs.append(("viser_live_cloth", functools.partial(shoot_live, "cloth")))
        for label, job in jobs:
            img, cov = job()
            size = save_small(str(out / f"{label}.png"), img, args.width)
            flag = "" if cov.fraction >= 0.01 else "  NOT IN FRAME"
            print(f"{label:<20} drawn {100 * cov.fraction:5.1f} %  box {100 * cov.bbox_fraction:5.1f} %  "
                  f"{size / 1e3:5.1f} KB  {out / (label + '.png')}{flag}", flush=True)  # fmt: skip
            if flag:
                bad.append(label)
    if bad:
        print(f"particleviz: error: not in frame: {', '.join(bad)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
