"""Test helpers: a free local port and a minimal viser websocket client that decodes scene messages."""

from __future__ import annotations

import socket
import time
import urllib.request
from typing import Any

import numpy as np


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def fetch(url: str, timeout: float = 5.0) -> tuple[int, str]:
    """GET ``url``; returns (status, body text)."""
    with urllib.request.urlopen(url, timeout=timeout) as r:
        return r.status, r.read().decode("utf-8", "replace")


def decode_viser_packet(data: bytes) -> list[dict[str, Any]]:
    """Decode one viser 1.1 websocket packet into its messages; binary placeholders become numpy arrays.

    Layout: u64 msgpack size, u64 zstd size, zstd(msgpack {messages, binaryBufferLengths}), then the raw
    binary buffers, each 8-byte aligned.
    """
    import msgspec.msgpack
    import zstandard

    inner_len = int.from_bytes(data[0:8], "little")
    comp_len = int.from_bytes(data[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(data[16 : 16 + comp_len], max_output_size=inner_len)
    payload = msgspec.msgpack.decode(inner)
    buffers, offset = [], 16 + comp_len
    for n in payload.get("binaryBufferLengths", ()):
        offset += (8 - offset % 8) % 8
        buffers.append(data[offset : offset + n])
        offset += n

    def resolve(v: Any) -> Any:
        if isinstance(v, dict):
            if "__binary_index" in v and "dtype" in v:
                return np.frombuffer(buffers[v["__binary_index"]], dtype=np.dtype(v["dtype"]))
            return {k: resolve(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [resolve(x) for x in v]
        return v

    return [resolve(m) for m in payload["messages"]]


class ViserClient:
    """Synchronous websocket client speaking viser's subprotocol; collects decoded messages."""

    def __init__(self, port: int, timeout: float = 5.0) -> None:
        import viser
        from websockets.sync.client import connect

        self.ws = connect(
            f"ws://127.0.0.1:{port}",
            subprotocols=[f"viser-v{viser.__version__}"],
            open_timeout=timeout,
            max_size=None,
        )
        self.messages: list[dict[str, Any]] = []

    def receive_until(self, predicate, timeout: float = 5.0) -> dict[str, Any]:
        """Read packets until a message satisfies ``predicate``; returns it (AssertionError on timeout)."""
        for m in self.messages:
            if predicate(m):
                return m
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                data = self.ws.recv(timeout=max(deadline - time.monotonic(), 0.01))
            except TimeoutError:
                break
            if isinstance(data, bytes):
                new = decode_viser_packet(data)
                self.messages.extend(new)
                for m in new:
                    if predicate(m):
                        return m
        raise AssertionError(f"no matching message within {timeout} s; got types {self.types()}")

    def types(self) -> list[str]:
        return [m.get("type", "?") for m in self.messages]

    def close(self) -> None:
        self.ws.close()
