"""End to end: headless Debian chromium loads the live view and draws the particles (WebGL via SwiftShader).

Needs ``/usr/bin/chromium`` (Debian packages ``chromium`` + ``chromium-common``). Under CI (``CI=true``)
a missing chromium fails the test; locally it skips. Set ``PARTICLEVIZ_SCREENSHOT=path.png`` to keep
the screenshot.
"""

from __future__ import annotations

import os
import shutil
import struct
import subprocess
import zlib
from pathlib import Path

import numpy as np
import pytest
from _viser_helpers import free_port

from particleviz.record.base import Frame, SceneInfo
from particleviz.record.viser_sink import ViserSink

pytestmark = [pytest.mark.browser, pytest.mark.timeout(120)]

PARTICLE_RGB = (230, 20, 160)  # a magenta that no part of viser's page uses


def find_chromium() -> str:
    path = shutil.which("chromium") or ("/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None)
    if path is None:
        msg = "chromium not found (Debian: apt-get install -y chromium)"
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(msg)
        pytest.skip(msg)
    return path


def read_png(path: Path) -> np.ndarray:
    """Decode an 8-bit, non-interlaced RGB/RGBA PNG into an ``(H, W, C)`` uint8 array."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    pos, idat, header = 8, b"", None
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind, body = data[pos + 4 : pos + 8], data[pos + 8 : pos + 8 + length]
        pos += 12 + length
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
    assert header is not None
    w, h, depth, color_type, _, _, interlace = header
    assert depth == 8 and interlace == 0 and color_type in (2, 6), header
    c = 3 if color_type == 2 else 4
    raw = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(h, 1 + w * c)
    out = np.zeros((h, w * c), np.int32)
    for y in range(h):
        f, line = raw[y, 0], raw[y, 1:].astype(np.int32)
        prev = out[y - 1] if y else np.zeros(w * c, np.int32)
        if f == 0:
            out[y] = line
        elif f == 2:
            out[y] = (line + prev) & 255
        else:  # 1 (sub), 3 (average), 4 (paeth) depend on the left neighbour: per byte
            row = out[y]
            for x in range(w * c):
                a = row[x - c] if x >= c else 0
                b = prev[x]
                if f == 1:
                    p = a
                elif f == 3:
                    p = (a + b) // 2
                else:
                    cc = prev[x - c] if x >= c else 0
                    pa, pb, pc = abs(b - cc), abs(a - cc), abs(a + b - 2 * cc)
                    p = a if pa <= pb and pa <= pc else (b if pb <= pc else cc)
                row[x] = (line[x] + p) & 255
    return out.reshape(h, w, c).astype(np.uint8)


def screenshot(chromium: str, url: str, out: Path, profile: Path, budget_ms: int = 8000) -> None:
    cmd = [
        chromium, "--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader", "--disable-quic", "--no-first-run", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--disable-extensions", "--mute-audio",
        f"--user-data-dir={profile}", f"--screenshot={out}", "--window-size=1280,800",
        "--hide-scrollbars", f"--virtual-time-budget={budget_ms}", url,
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=90, stdin=subprocess.DEVNULL)
    assert out.exists(), f"chromium wrote no screenshot (rc {proc.returncode}):\n{proc.stderr[-3000:]}"


def cloth_scene(n: int = 24) -> tuple[SceneInfo, np.ndarray]:
    g = np.stack(np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n)), -1).reshape(-1, 2)
    z = 0.8 + 0.25 * np.sin(2.0 * g[:, 0]) * np.cos(2.0 * g[:, 1])
    pos = np.c_[g, z]
    idx = np.arange(n * n).reshape(n, n)
    springs = np.r_[np.c_[idx[:, :-1].ravel(), idx[:, 1:].ravel()], np.c_[idx[:-1].ravel(), idx[1:].ravel()]]
    return SceneInfo("cloth", 3, springs=springs, radius=0.03, color=PARTICLE_RGB), pos


def analyse(png: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The screenshot, the mask of pixels unlike the background, and the mask of particle-coloured ones."""
    img = read_png(png)[..., :3].astype(np.int32)
    background = np.median(img.reshape(-1, 3), axis=0)
    differs = np.abs(img - background).sum(axis=-1) > 30
    # the renderer lightens the colour (tone mapping: (230, 20, 160) shows as about (239, 109, 196)),
    # so look for its hue: strong red and blue, little green; the UI's blue and the grey grid do not match
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    magenta = (r > 180) & (b > 130) & (g < r - 80) & (g < b - 50)
    return img, differs, magenta


def test_browser_shows_particles(tmp_path):
    chromium = find_chromium()
    scene, pos = cloth_scene()
    sink = ViserSink(port=free_port(), open_message=False, point_shading="flat")
    sink.open(scene)
    try:
        sink.write(Frame(0, 0.0, pos))
        sink.flush()
        # software WebGL on a busy 2-core machine can need longer than the first budget to draw the scene:
        # take the screenshot again with a longer virtual-time budget before judging it
        for attempt, budget in enumerate((8000, 16000, 30000)):
            png = tmp_path / f"view{attempt}.png"
            screenshot(chromium, sink.url + "/", png, tmp_path / f"profile{attempt}", budget_ms=budget)
            img, differs, magenta = analyse(png)
            if differs.mean() > 0.02 and magenta.sum() > 2000:
                break
    finally:
        sink.close()
    keep = os.environ.get("PARTICLEVIZ_SCREENSHOT")
    if keep:
        shutil.copyfile(png, keep)
    assert img.shape[:2] == (800, 1280)
    assert differs.mean() > 0.02, "the page looks blank"
    assert magenta.sum() > 2000, f"only {magenta.sum()} particle-coloured pixels"
