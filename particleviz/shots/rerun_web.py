"""Rerun's own web viewer serving one ``.rrd`` on 127.0.0.1 (``rerun --serve-web``), for screenshots.

rerun-sdk 0.41's ``rerun`` binary ships the web viewer (wasm) and needs no network: it serves the page
on ``--web-viewer-port`` and the recording over gRPC on ``--port``; the page's ``?url=`` names the latter.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time
import urllib.parse
import urllib.request
from pathlib import Path

from .chromium import stop_process


def rerun_binary() -> str:
    """The ``rerun`` viewer binary shipped in rerun-sdk's wheel (``rerun_cli/rerun``), else the one on PATH.

    The ``rerun`` script in the venv's ``bin`` is a Python wrapper that starts this binary as a child;
    stopping the wrapper would leave the viewer running, so the binary is started directly.
    """
    try:
        import rerun_cli

        local = Path(rerun_cli.__file__).parent / "rerun"
        if local.exists():
            return str(local)
    except ImportError:
        pass
    found = shutil.which("rerun")
    if found is None:
        raise FileNotFoundError("the rerun binary (rerun-sdk) is not installed")
    return found


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class RerunWebViewer:
    """``rerun --serve-web FILE`` bound to 127.0.0.1; :attr:`url` is the page that shows the file."""

    def __init__(self, rrd: str | os.PathLike[str], timeout: float = 30.0) -> None:
        self.grpc_port, self.web_port = free_port(), free_port()
        env = dict(os.environ, RERUN_ANALYTICS="false")
        cmd = [
            rerun_binary(),
            "--serve-web",
            "--bind",
            "127.0.0.1",
            "--port",
            str(self.grpc_port),
            "--web-viewer-port",
            str(self.web_port),
            "--hide-welcome-screen",
            str(rrd),
        ]
        self._proc = subprocess.Popen(
            cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env
        )
        deadline = time.monotonic() + timeout
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{self.web_port}/", timeout=2):
                    break
            except OSError:
                if time.monotonic() > deadline or self._proc.poll() is not None:
                    self.close()
                    raise RuntimeError(f"rerun --serve-web did not start (rc {self._proc.poll()})") from None
                time.sleep(0.1)

    @property
    def url(self) -> str:
        source = f"rerun+http://127.0.0.1:{self.grpc_port}/proxy"
        return f"http://127.0.0.1:{self.web_port}/?url={urllib.parse.quote(source, safe='')}"

    def close(self) -> None:
        stop_process(self._proc)

    def __enter__(self) -> RerunWebViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
