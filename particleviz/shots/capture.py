"""Taking a screenshot of a viewer once it has drawn the scene, and where each viewer draws it.

A page is ready when the view region holds drawn pixels and two screenshots in a row agree (the
wasm viewer has loaded, the data arrived, the camera settled). Regions are ``(x0, y0, x1, y1)`` pixels
of a ``width`` × ``height`` page.
"""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable

import numpy as np

from .chromium import Browser, screenshot_virtual_time
from .pixels import Coverage, coverage, read_png


def rerun_view_region(width: int, height: int) -> tuple[int, int, int, int]:
    """The spatial view of particleviz's Rerun blueprint: the left 3/5, under the top bar, above the
    collapsed time panel."""
    return (4, 70, int(0.58 * width), height - 45)


def viser_view_region(width: int, height: int) -> tuple[int, int, int, int]:
    """The 3-D canvas of a viser page left of its control panel."""
    return (0, 0, width - 380, height)


def saturated(img: np.ndarray, region: tuple[int, int, int, int], spread: int = 70) -> int:
    """Pixels in ``region`` whose channels differ by more than ``spread`` (coloured, not grey/white)."""
    x0, y0, x1, y1 = region
    sub = img[y0:y1, x0:x1].astype(np.int16)
    return int(((sub.max(axis=-1) - sub.min(axis=-1)) > spread).sum())


def near_colour(
    img: np.ndarray, region: tuple[int, int, int, int], rgb: tuple[int, int, int], tol: int = 60
) -> int:
    """Pixels in ``region`` within ``tol`` (summed over channels) of the colour ``rgb``."""
    x0, y0, x1, y1 = region
    sub = img[y0:y1, x0:x1].astype(np.int16)
    return int((np.abs(sub - np.array(rgb, np.int16)).sum(axis=-1) <= tol).sum())


def rerun_ready(width: int, height: int) -> Callable[[np.ndarray], bool]:
    """Rerun has loaded the recording when the energy plot (right of the view) shows the kinetic
    energy's fixed colour (the welcome page and an empty viewer do not)."""
    from ..record.rerun_sink import SERIES

    region = (int(0.6 * width), 40, width, height - 45)
    return lambda img: near_colour(img, region, SERIES["kinetic"][0]) >= 30


def viser_ready(width: int, height: int) -> Callable[[np.ndarray], bool]:
    """viser has drawn the page when its canvas holds coloured pixels (particles, colliders) and its
    panel shows the blue buttons and the energy plot's kinetic line."""
    from ..record.rerun_sink import SERIES

    view, panel = viser_view_region(width, height), (width - 380, 0, width, height)

    def ready(img: np.ndarray) -> bool:
        return (
            saturated(img, view) >= 150
            and near_colour(img, panel, (34, 139, 230)) >= 400
            and near_colour(img, panel, SERIES["kinetic"][0]) >= 15
        )

    return ready


#: removes viser's "software WebGL" notice, which covers the top left of the canvas
HIDE_VISER_NOTICES = "document.querySelectorAll('.mantine-Notification-root').forEach(e => e.remove())"


def capture(
    browser: Browser,
    url: str,
    region: tuple[int, int, int, int],
    *,
    ready: Callable[[np.ndarray], bool] | None = None,
    before: str | None = None,
    timeout: float = 40.0,
    settle: float = 1.0,
    min_wait: float = 3.0,
) -> tuple[np.ndarray, Coverage]:
    """Open ``url``; return ``(image, coverage of region)`` once ``ready(image)`` holds and two
    screenshots ``settle`` seconds apart agree, but not before ``min_wait`` seconds (viser fades new
    objects in). At ``timeout`` seconds, whatever is on screen then. ``before``: JavaScript run before
    each screenshot."""
    t0 = time.monotonic()
    browser.open(url)
    deadline = t0 + timeout
    prev: np.ndarray | None = None
    while True:
        time.sleep(settle)
        if before:
            browser.evaluate(before)
        img = read_png(browser.png())
        steady = (
            prev is not None and prev.shape == img.shape and np.abs(prev.astype(np.int16) - img).mean() < 0.3
        )
        done = steady and (ready is None or ready(img)) and time.monotonic() - t0 >= min_wait
        if done or time.monotonic() > deadline:
            return img, coverage(img, region)
        prev = img


def capture_virtual(
    url: str,
    region: tuple[int, int, int, int],
    width: int,
    height: int,
    *,
    ready: Callable[[np.ndarray], bool] | None = None,
    budgets_ms: tuple[int, ...] = (12000, 20000, 30000),
) -> tuple[np.ndarray, Coverage]:
    """Screenshot ``url`` in virtual time (see :func:`screenshot_virtual_time`), trying longer budgets
    until ``ready(image)`` holds (software WebGL on a busy machine can need more than the first); where
    none gives a ready page, or virtual time never runs out, :func:`capture` in real time (up to 60 s):
    on a loaded machine the budget can run out before the page's script and data arrive."""
    img = np.zeros((height, width, 3), np.uint8)
    for budget in budgets_ms:
        try:
            img = read_png(screenshot_virtual_time(url, width, height, budget))
        except subprocess.TimeoutExpired:  # the page never let virtual time run out (a loaded machine)
            break
        if ready is None or ready(img):
            return img, coverage(img, region)
    with Browser(width, height) as browser:
        return capture(browser, url, region, ready=ready, timeout=60.0)
