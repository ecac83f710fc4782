"""Measuring a screenshot: is the scene in frame? And saving small PNGs for the docs."""

from __future__ import annotations

import io
import os
from dataclasses import dataclass

import numpy as np


def read_png(data: bytes) -> np.ndarray:
    """Decode PNG bytes into an ``(H, W, 3)`` uint8 array (Pillow, which rerun-sdk depends on)."""
    from PIL import Image

    with Image.open(io.BytesIO(data)) as im:
        return np.asarray(im.convert("RGB"))


@dataclass(frozen=True)
class Coverage:
    """What is drawn in a region of a screenshot.

    Attributes:
        fraction: share of the region's pixels unlike its background (its most common colour).
        bbox: ``(x0, y0, x1, y1)`` of those pixels in region coordinates, or None.
        bbox_fraction: the bounding box's area over the region's.
    """

    fraction: float
    bbox: tuple[int, int, int, int] | None
    bbox_fraction: float


def coverage(img: np.ndarray, region: tuple[int, int, int, int] | None = None, tol: int = 24) -> Coverage:
    """Measure ``img`` ((H, W, 3) uint8) inside ``region`` ``(x0, y0, x1, y1)`` (default: all of it).

    The background is the region's most common colour after dropping the lowest 3 bits (so a gradient or
    a little noise stays background); a pixel is drawn when its colour differs from it by more than
    ``tol`` summed over the channels. Rows and columns with fewer than 0.5 % drawn pixels do not extend
    the bounding box (stray labels and anti-aliasing).
    """
    h, w = img.shape[:2]
    x0, y0, x1, y1 = region if region is not None else (0, 0, w, h)
    sub = img[y0:y1, x0:x1].astype(np.int32)
    q = (sub >> 3).reshape(-1, 3)
    keys = (q[:, 0] << 10) | (q[:, 1] << 5) | q[:, 2]
    mode = int(np.bincount(keys).argmax())
    bg = (np.array([(mode >> 10) & 31, (mode >> 5) & 31, mode & 31]) << 3) + 4
    # a vertical gradient background: compare each row to its own most common colour as well
    drawn = np.abs(sub - bg).sum(axis=-1) > tol
    row_bg = np.median(sub, axis=1, keepdims=True)
    drawn &= np.abs(sub - row_bg).sum(axis=-1) > tol
    frac = float(drawn.mean())
    rows, cols = drawn.mean(axis=1) > 0.005, drawn.mean(axis=0) > 0.005
    if not rows.any() or not cols.any():
        return Coverage(frac, None, 0.0)
    ys, xs = np.flatnonzero(rows), np.flatnonzero(cols)
    box = (int(xs[0]), int(ys[0]), int(xs[-1]) + 1, int(ys[-1]) + 1)
    area = (box[2] - box[0]) * (box[3] - box[1]) / float(drawn.size)
    return Coverage(frac, box, area)


def save_small(path: str, img: np.ndarray, width: int = 640) -> int:
    """Save ``img`` downscaled to ``width`` pixels (Lanczos) as an optimised PNG; returns its bytes."""
    from PIL import Image

    im = Image.fromarray(img)
    if im.width > width:
        im = im.resize((width, round(im.height * width / im.width)), Image.Resampling.LANCZOS)
    im = im.quantize(colors=255, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    im.save(path, optimize=True)
    return os.path.getsize(path)
