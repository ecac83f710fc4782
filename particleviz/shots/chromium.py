"""Screenshots of local pages in headless Chromium, driven over the DevTools protocol in real time.

``--screenshot`` with ``--virtual-time-budget`` does not wait for WebAssembly to compile or for a
viewer to stream its data (Rerun's web viewer shows an empty page then), so :class:`Browser` starts
Chromium with a DevTools port, navigates, and captures the page when the caller says it is ready
(real seconds). Pages are only ever loaded from 127.0.0.1. Uses ``websockets`` (a viser dependency).
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

#: flags for a headless, offline, software-rendered Chromium (WebGL through SwiftShader)
FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-quic", "--no-first-run", "--disable-background-networking", "--disable-component-update",
    "--disable-sync", "--disable-extensions", "--mute-audio", "--hide-scrollbars",
    # a page driven over DevTools must keep animating (viser fades new objects in on animation frames)
    "--disable-renderer-backgrounding", "--disable-background-timer-throttling",
    "--disable-backgrounding-occluded-windows",
)  # fmt: skip


#: run in every page before its own scripts: WebGL's WEBGL_debug_renderer_info extension is not offered
#: (so the unmasked renderer, "SwiftShader", is not readable) and UNMASKED_VENDOR/RENDERER read generic
_MASK_RENDERER = """
(() => {
  for (const C of [self.WebGLRenderingContext, self.WebGL2RenderingContext]) {
    if (!C) continue;
    const getExtension = C.prototype.getExtension, getParameter = C.prototype.getParameter;
    const getSupported = C.prototype.getSupportedExtensions;
    C.prototype.getExtension = function (name) {
      return name === "WEBGL_debug_renderer_info" ? null : getExtension.call(this, name);
    };
    C.prototype.getSupportedExtensions = function () {
      return (getSupported.call(this) || []).filter(n => n !== "WEBGL_debug_renderer_info");
    };
    C.prototype.getParameter = function (p) {
      if (p === 0x9245 || p === 0x9246) return "WebGL";
      return getParameter.call(this, p);
    };
  }
})();
"""


def find_chromium() -> str | None:
    """Path of a Chromium binary (``chromium``, Debian's package), or None."""
    return shutil.which("chromium") or ("/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None)


def screenshot_virtual_time(url: str, width: int = 1280, height: int = 800, budget_ms: int = 10000) -> bytes:
    """A PNG of ``url`` after ``budget_ms`` of *virtual* time (``--virtual-time-budget``).

    For pages that animate on every frame with software WebGL (viser's three.js scene fades objects in
    over many frames; at a few frames per second of SwiftShader on a busy machine, real time would take
    minutes): virtual time runs the page's timers and animation frames as fast as the renderer can.
    Not for Rerun's web viewer, whose WebAssembly loads and streams in real time (use :class:`Browser`).
    """
    exe = find_chromium()
    if exe is None:
        raise FileNotFoundError("chromium not found (Debian: apt-get install -y chromium)")
    host = url.split("//", 1)[-1].split("/", 1)[0].split(":", 1)[0]
    if host not in ("127.0.0.1", "localhost"):
        raise ValueError(f"only local pages are loaded, not {url!r}")
    with tempfile.TemporaryDirectory(prefix="particleviz-chromium-") as profile:
        out = Path(profile) / "shot.png"
        cmd = [exe, *FLAGS, f"--user-data-dir={profile}", f"--screenshot={out}",
               f"--window-size={width},{height}", f"--virtual-time-budget={budget_ms}", url]  # fmt: skip
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
        if not out.exists():
            raise RuntimeError(f"chromium wrote no screenshot (rc {proc.returncode}): {proc.stderr[-2000:]}")
        return out.read_bytes()


class Browser:
    """One headless Chromium with one page, for screenshots.

    Args:
        width, height: window size in CSS pixels.
        binary: the Chromium executable (default :func:`find_chromium`).
    """

    def __init__(self, width: int = 1280, height: int = 800, binary: str | None = None) -> None:
        from websockets.sync.client import connect

        exe = binary or find_chromium()
        if exe is None:
            raise FileNotFoundError("chromium not found (Debian: apt-get install -y chromium)")
        self._profile = tempfile.mkdtemp(prefix="particleviz-chromium-")
        cmd = [
            exe,
            *FLAGS,
            f"--user-data-dir={self._profile}",
            f"--window-size={width},{height}",
            "--remote-debugging-address=127.0.0.1",
            "--remote-debugging-port=0",
            "about:blank",
        ]
        self._proc = subprocess.Popen(
            cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        port_file = Path(self._profile) / "DevToolsActivePort"
        deadline = time.monotonic() + 30.0
        while not (port_file.exists() and port_file.read_text().strip()):
            if time.monotonic() > deadline or self._proc.poll() is not None:
                self.close()
                raise RuntimeError("chromium did not open its DevTools port")
            time.sleep(0.05)
        port = int(port_file.read_text().split()[0])
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
            pages = [t for t in json.load(r) if t.get("type") == "page"]
        self._ws = connect(pages[0]["webSocketDebuggerUrl"], max_size=None, open_timeout=10)
        self._id = 0
        self.width, self.height = width, height
        self.call("Page.enable")
        # SwiftShader is named to the page through WebGL's renderer string, and Rerun's viewer then
        # draws a "Software rasterizer" badge into its top bar (on the canvas, where no CSS reaches): the
        # renderer's name is withheld from pages, nothing else about the rendering changes
        self.call("Page.addScriptToEvaluateOnNewDocument", source=_MASK_RENDERER)
        self.call(
            "Emulation.setDeviceMetricsOverride",
            width=width,
            height=height,
            deviceScaleFactor=1,
            mobile=False,
        )

    def call(self, method: str, timeout: float = 30.0, **params: Any) -> dict[str, Any]:
        """Send one DevTools command and return its result (events in between are dropped)."""
        self._id += 1
        self._ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        deadline = time.monotonic() + timeout
        while True:
            msg = json.loads(self._ws.recv(timeout=max(deadline - time.monotonic(), 0.01)))
            if msg.get("id") == self._id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})

    def open(self, url: str) -> None:
        """Navigate to ``url`` (must be on 127.0.0.1 or localhost)."""
        host = url.split("//", 1)[-1].split("/", 1)[0].split(":", 1)[0]
        if host not in ("127.0.0.1", "localhost"):
            raise ValueError(f"only local pages are loaded, not {url!r}")
        self.call("Page.navigate", url=url)
        self._wait_event("Page.loadEventFired", timeout=30.0)

    def _wait_event(self, method: str, timeout: float) -> bool:
        """Read messages until the event ``method`` arrives (True) or ``timeout`` seconds pass."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                msg = json.loads(self._ws.recv(timeout=max(deadline - time.monotonic(), 0.01)))
            except TimeoutError:
                return False
            if msg.get("method") == method:
                return True
        return False

    def evaluate(self, expression: str) -> Any:
        """Value of a JavaScript expression in the page."""
        r = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        return r.get("result", {}).get("value")

    def blank(self) -> None:
        """Show an empty page (stops the previous page's rendering, which competes for the CPU)."""
        self.call("Page.navigate", url="about:blank")
        self._wait_event("Page.loadEventFired", timeout=10.0)

    def png(self) -> bytes:
        """A PNG screenshot of the viewport."""
        for attempt in range(20):  # right after a navigation the page can be between renderers
            try:
                return base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
            except RuntimeError:
                if attempt == 19:
                    raise
                time.sleep(0.25)
        raise AssertionError("unreachable")

    def close(self) -> None:
        """Stop Chromium and delete its profile."""
        ws = getattr(self, "_ws", None)
        if ws is not None:
            ws.close()
        stop_process(self._proc)
        shutil.rmtree(self._profile, ignore_errors=True)

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def stop_process(proc: subprocess.Popen) -> None:
    """Terminate ``proc`` (SIGTERM), and kill it if it has not exited within 10 s."""
    if proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
